"""What ``dynobs run`` (and each host of ``dynobs launch``) starts, and with which command.

:class:`RunOptions` is the whole run as the user asked for it; :func:`plan` turns the service
graph into the services to start (templates expanded, excluded and uninstalled optional
services dropped, type-checked); :func:`command_for` gives each one's command line with no
per-service branch: the run-level settings (:func:`run_settings`) reach a service only
through its graph entry's ``run_params``, then the graph's, the launch file's and the command
line's ``[params.SERVICE]`` follow as ``--set`` (design §10); :func:`process_specs` hands the
result to the supervisor with each service's restart policy (design §11).
"""

from __future__ import annotations

import signal
import sys
from collections.abc import Collection, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from deploy.graph import DEFAULT_GRAPH, Graph, ServiceSpec, param_services
from deploy.supervisor import ALWAYS, NEVER, ProcessSpec, say
from protocol import keys
from services.params import to_set_args
from transport.config import DEFAULT_ROUTER_ENDPOINT

if TYPE_CHECKING:
    from services.bag.source import BagConfig
    from sim.scenario import Scenario

SIMULATOR = "simulator"
"""The source of every sample: started last, once everything downstream is listening."""
DEFAULT_SCENARIO = Path(__file__).resolve().parent.parent / "sim/scenarios/paper/fig18.toml"


def check_classifier(method: str) -> None:
    """Build `method` once: a typo or a missing weight file fails here, not as a dead process
    after everything else started. ValueError if it calls itself by another name."""
    from services.classifiers import registry

    classifier = registry.create(method)
    if classifier.name != method:
        raise ValueError(f"classifier registered as {method!r} calls itself "
                         f"{classifier.name!r}")


def loadable_methods(requested: Sequence[str] | None) -> list[str]:
    """The classifier names to run: `requested`, or every registered one that builds (in
    ``dynobs eval``'s order: the paper's, then plugins by name).

    Returns the classes' own ``name`` (the key they publish on); a requested method that does
    not load is an error, a default one is skipped with a warning.
    """
    from deploy.results import default_order
    from services.classifiers import registry

    names = list(requested) if requested is not None else default_order()
    out: list[str] = []
    for n in names:
        try:
            cls = registry.load(n)
            # Constructing catches what importing does not (e.g. missing STA weights), here
            # rather than as a dead child process after everything else started.
            registry.create(n)
        except Exception as exc:
            if requested is not None:
                raise ValueError(f"--methods: {n}: {exc}") from exc
            say(f"warning: classifier {n!r} does not load, skipped ({type(exc).__name__}: {exc})",
                sys.stderr)
            continue
        if cls.name != n:
            raise ValueError(f"classifier registered as {n!r} calls itself {cls.name!r}")
        out.append(n)
    return out


@dataclass
class RunOptions:
    scenario: Path = DEFAULT_SCENARIO
    methods: list[str] | None = None
    """None = every registered classifier that loads."""
    realtime: bool = False
    listen: str = DEFAULT_ROUTER_ENDPOINT
    robot: str = keys.DEFAULT_ROBOT
    graph: Path = DEFAULT_GRAPH
    start_timeout_s: float = 60.0
    """How long the services may take to come up (torch imports are slow on a busy host)."""
    await_timeout_s: float = 10.0
    status_interval_s: float = 1.0
    wait_for: tuple[str, ...] = ()
    """Services outside the graph (a recorder, a viewer, a test probe) whose liveliness token
    must be present before the simulator starts, so they miss nothing."""
    score: bool = True
    """Attach a recorder and print the design §7 score table at the end."""
    exclude: tuple[str, ...] = ()
    """Services of the graph not to start (e.g. ``controller`` for an open-loop run); what
    then has no input publisher and is optional is dropped too."""
    treat_all_static: bool = False
    """The controller predicts every track as standing still (what classification buys)."""
    fusion_rule: str | None = None
    """Fusion's vote rule; None = the fusion node's default."""
    fusion_deadline_s: float | None = None
    """Fusion's per-seq deadline; None = half of `await_timeout_s` in lockstep, the fusion
    node's own default in real time."""
    record_timeout_s: float = 5.0
    """After the last sample, how long the recorder may wait for the last messages."""
    record: Path | None = None
    """Also run ``deploy.record`` into this MCAP file (design §8), waited for like `wait_for`
    and stopped with SIGINT after the run so it finishes the file."""
    viz: bool = False
    """Also run the live viewer ``deploy.viz`` (a Foxglove WebSocket server on 127.0.0.1),
    waited for like `wait_for` so it shows sample 0, and stopped with SIGINT after the run."""
    viz_port: int = 8765
    """The viewer's WebSocket port (0 = any free one; the viewer logs which)."""
    viz_linger: bool = False
    """After the run the viewer (and the services) stay up until Ctrl-C (``--viz-linger``)."""
    with_services: tuple[str, ...] = ()
    """Opt-in services of the graph to start too (``--with ros2``: the ROS 2 bridge)."""
    params: dict[str, dict[str, Any]] = field(default_factory=dict)
    """Service id -> config field -> value, merged over the graph's ``[params]`` (a launch
    file's ``[params.SERVICE]``, ``dynobs run --set SERVICE.FIELD=VALUE``)."""
    bag: BagConfig | None = None
    """Play this recording instead of simulating `scenario` (``--bag``; deploy/bag_run.py)."""
    secure: Path | None = None
    """``--secure DIR``: a secrets directory (``dynobs secrets init``); the router admits only
    its identities and applies the graph's access control, each service authenticates as
    itself (deploy/secure.py, docs/security.md). None: the unsecured default."""

    def __post_init__(self) -> None:
        for name, table in self.params.items():
            if not isinstance(name, str) or not isinstance(table, Mapping):
                raise ValueError(f"params: expected service -> {{field: value}}, got "
                                 f"{name!r}: {table!r}")
        if not 0 <= self.viz_port <= 65535:
            raise ValueError(f"viz_port: must be 0..65535, got {self.viz_port}")
        for name in ("start_timeout_s", "await_timeout_s", "status_interval_s",
                     "record_timeout_s"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name}: must be > 0, got {getattr(self, name)}")
        if self.fusion_deadline_s is not None and not self.fusion_deadline_s > 0:
            raise ValueError(f"fusion_deadline_s: must be > 0, got {self.fusion_deadline_s}")


def plan(
    graph: Graph, opts: RunOptions, methods: Sequence[str], scenario: Scenario | None = None
) -> tuple[Graph, list[str]]:
    """The graph to run (templates expanded, `opts.exclude` and missing optional services
    dropped, no ``needs_goal`` service such as the controller for a scripted `scenario`) +
    warnings."""
    g = graph.expand(methods)
    warnings = []
    known = param_services(graph) | set(methods)
    for name in opts.params:
        if name not in known:
            raise ValueError(f"params: no service {name!r} in {g.source}; one of "
                             f"{', '.join(sorted(known))}")
    names = {s.name for s in g.services}
    unknown = sorted(set(opts.exclude) - names)
    if unknown:
        raise ValueError(f"exclude: no such service(s) {unknown} in {g.source}")
    if "simulator" in opts.exclude:
        raise ValueError("exclude: the simulator cannot be left out")
    drop = list(opts.exclude)
    unknown_with = sorted(set(opts.with_services) - names)
    if unknown_with:
        raise ValueError(f"with: no such service(s) {unknown_with} in {g.source}")
    drop += [s.name for s in g.services
             if s.opt_in and s.name not in opts.with_services and s.name not in drop]
    if scenario is not None and scenario.robot.goal is None:
        # The controller refuses a scenario without a goal; the script moves the robot.
        drop += [s.name for s in g.services if s.needs_goal and s.name not in drop]
    missing = [s.name for s in g.services
               if s.optional and s.name not in drop and not s.installed()]
    for name in missing:
        warnings.append(f"optional service {name!r} ({g.service(name).module}) not installed")
    g, starved = g.without([*drop, *missing]).prune()
    for name in starved:
        warnings.append(f"optional service {name!r} skipped: nothing publishes its inputs")
    problems = g.check()
    if problems:
        raise ValueError("service graph: " + "; ".join(problems))
    return g, warnings


def run_settings(opts: RunOptions, g: Graph) -> dict[str, Any]:
    """The run-level settings of :data:`deploy.graph.RUN_SETTINGS` for a run of `g` with
    `opts`; a service's ``run_params`` pick from these, and None is not passed."""
    lockstep = not opts.realtime
    fusion_deadline_s = opts.fusion_deadline_s
    if fusion_deadline_s is None and lockstep:
        fusion_deadline_s = opts.await_timeout_s / 2.0
    return {
        "pacing": "lockstep" if lockstep else "realtime",
        "await_keys": g.lockstep_keys(opts.robot) if lockstep else None,
        "await_timeout_s": opts.await_timeout_s if lockstep else None,
        "has_controller": True if g.publishers("control/cmd_vel") else None,
        "linger": True,
        "fusion_deadline_s": fusion_deadline_s,
        "fusion_rule": opts.fusion_rule,
        "treat_all_static": True if opts.treat_all_static else None,
        # In lockstep the controller must wait for this seq's tracks, which may themselves
        # wait up to fusion's deadline: answer before the simulator gives up on the sample.
        "controller_deadline_s": 0.75 * opts.await_timeout_s if lockstep else None,
    }


def command_for(spec: ServiceSpec, opts: RunOptions, g: Graph) -> list[str]:
    """How `spec` is started in a run of `g` with `opts` (see the module docstring)."""
    argv = [sys.executable, "-m", spec.module, "--connect", opts.listen, "--robot", opts.robot]
    if opts.secure is not None:  # each service authenticates as itself (docs/security.md)
        argv += ["--secure", str(opts.secure)]
    argv += spec.command_args(scenario=str(opts.scenario))
    settings = run_settings(opts, g)
    argv += to_set_args({name: settings[setting] for name, setting in spec.run_params
                         if settings[setting] is not None})
    argv += to_set_args(g.params_for(spec.name))
    argv += to_set_args(opts.params.get(spec.name, {}))
    return argv


def parse_service_sets(items: Sequence[str]) -> dict[str, dict[str, str]]:
    """``dynobs run --set SERVICE.FIELD=VALUE`` items as service -> field -> value text;
    ValueError naming a malformed item."""
    out: dict[str, dict[str, str]] = {}
    for item in items:
        target, sep, value = item.partition("=")
        service, dot, name = target.strip().partition(".")
        if not sep or not dot or not service or not name:
            raise ValueError(f"--set {item!r}: expected SERVICE.FIELD=VALUE, e.g. "
                             "features.min_beams=3 or fusion.node.deadline_s=0.2")
        out.setdefault(service, {})[name] = value
    return out


def scored_methods(g: Graph) -> list[str]:
    """The reports a recorder of graph `g` expects: each classifier, then ``fused``."""
    from deploy.results import FUSED

    names = [s.name for s in g.services]
    return [*g.methods, *([FUSED] if "fusion" in names else [])]


def has_features(g: Graph) -> bool:
    """Whether graph `g` runs the feature extractor, whose segments a recorder keeps for the
    reference rows of scoring (design §7)."""
    return any(s.name == "features" for s in g.services)


def connect_endpoint(listen: str) -> str:
    """Where a client on this host reaches a router listening on `listen` (a wildcard
    address is not something to connect to)."""
    for wildcard, local in (("0.0.0.0", "127.0.0.1"), ("[::]", "[::1]")):
        proto, sep, rest = listen.partition("/")
        if sep and rest.startswith(wildcard + ":"):
            return f"{proto}/{local}{rest[len(wildcard):]}"
    return listen


def process_specs(g: Graph, opts: RunOptions,
                  only: Collection[str] | None = None) -> list[ProcessSpec]:
    """The graph's services (or those named in `only`) as the supervisor runs them, the
    simulator last.

    The spine (every service that is neither a classifier, an instance of the per-method
    template, nor optional or opt-in) is essential: its death ends the run. The rest may die
    without ending it (fusion stops waiting for a dead classifier; the controller's watchdog
    stops the robot when fusion dies); each one's ``restart`` policy comes from the graph
    (design §11). `g` is expanded (:meth:`Graph.expand`), so its classifiers are the
    services named in ``g.methods``."""
    specs = [
        ProcessSpec(s.name, tuple(command_for(s, opts, g)),
                    policy=ALWAYS if s.restart else NEVER,
                    essential=not (s.per_method or s.name in g.methods or s.optional
                                   or s.opt_in))
        for s in g.services if only is None or s.name in only
    ]
    return sorted(specs, key=lambda spec: spec.name == SIMULATOR)


def observer_specs(opts: RunOptions) -> list[ProcessSpec]:
    """``--record`` and ``--viz``: processes outside the graph, stopped first with SIGINT so
    that the file is finished and the last sample shown."""
    endpoint = connect_endpoint(opts.listen)
    common: tuple[str, ...] = ("--connect", endpoint, "--robot", opts.robot)
    if opts.secure is not None:
        common += ("--secure", str(opts.secure), "--identity", "observer")
    specs = []
    if opts.record is not None:
        from deploy.record import SERVICE as RECORD

        specs.append(ProcessSpec(RECORD, (sys.executable, "-m", "deploy.record",
                                          str(opts.record), *common),
                                 stop_first=True, stop_signal=signal.SIGINT, stop_grace_s=30.0))
    if opts.viz:
        from deploy.viz import SERVICE as VIZ

        specs.append(ProcessSpec(VIZ, (sys.executable, "-m", "deploy.viz", *common,
                                       "--port", str(opts.viz_port)),
                                 stop_first=True, stop_signal=signal.SIGINT, stop_grace_s=10.0))
    return specs
