"""``dynobs run``: an embedded Zenoh router and every service of the graph as its own process.

Order of events: the router session opens (listening on ``--listen``); every service but the
simulator starts (``sys.executable -m MODULE``) and the launcher waits for all their
liveliness tokens (a node declares its token after its subscriptions, so then nothing can
miss sample 0); the simulator starts with ``--set node.linger=true`` and, in lockstep,
``node.awaits`` = every output downstream of it. While it runs one status line per second is
printed. When the simulator declares ``alive/simulator/done`` the per-stage counts are read
from the admin queryables and printed as a table, then every process gets SIGTERM (SIGKILL
after a grace period).

Score table: unless switched off, a recorder (:mod:`deploy.recorder`, a Zenoh client in this
process) is attached before the simulator starts; at the end its recording is scored by design
§7 exactly as ``dynobs eval`` scores an in-process run, and printed per method and ``fused``
(precision, recall, F1, time to detect, missed, with the run's collisions and minimum
clearance) after the counts table.

Several scenarios (``dynobs run A B ...``) run one after another, each with a fresh router
and fresh services (:func:`run_many`); the score is then also printed pooled over all, and
``--record run.mcap`` writes ``run-A.mcap``, ``run-B.mcap``.

``--record FILE.mcap`` and ``--viz`` add two more processes outside the graph,
``deploy.record`` (every message into an MCAP file) and ``deploy.viz`` (a Foxglove WebSocket
server on 127.0.0.1); the simulator waits for their tokens too, and at the end they get
SIGINT before the services stop, so the file is finished and the last sample shown.

Choices of the launcher:

- A scripted scenario (``[robot] script``, no goal) drives itself: the avoidance controller
  is not started and the simulator runs open loop, as ``dynobs eval`` runs every scenario.
- In lockstep, fusion's per-seq deadline is half the simulator's await timeout instead of its
  real-time default (50 ms): fusion then always waits for every live classifier, so its
  output does not depend on process scheduling (design §2: lockstep and in-process results
  must be identical), and still answers before the simulator gives up on the sample.
- A service's command line (:func:`deploy.run_plan.command_for`) is ``python -m MODULE``,
  the graph's ``args``, then ``--set FIELD=VALUE`` for each of its ``run_params`` whose run
  setting (:func:`deploy.run_plan.run_settings`) is not None, then its ``[params]`` of the
  graph, then those of the
  launch file and ``--set SERVICE.FIELD=VALUE`` (the last ``--set`` of a field wins).

Every process is owned by one :class:`deploy.supervisor.Supervisor` (design §11): a classifier
that crashes is started again after a backoff (``restart = "always"`` in the graph); fusion or
the controller that dies is reported and the run goes on; a stage of the spine that dies ends
it. The commands come from :mod:`deploy.run_plan`.

Exit status: 0 when every service exited 0, 1 when any failed (crashed, or had to be
killed), 2 for a bad command line or graph, 130 after Ctrl-C.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import logging
import sys
import threading
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import zenoh

from deploy.graph import DEFAULT_GRAPH, Graph, load_graph
from deploy.run_plan import (
    DEFAULT_SCENARIO,
    SIMULATOR,
    RunOptions,
    has_features,
    loadable_methods,
    observer_specs,
    parse_service_sets,
    plan,
    process_specs,
    scored_methods,
)
from deploy.secure import UNSECURED, open_listen_warning, run_router, secured_note
from deploy.status import counts_table, overload_table, status_line
from deploy.supervisor import (
    ServiceFailed,
    Supervisor,
    say,
    warn,
)
from protocol import keys
from transport.config import DEFAULT_ROUTER_ENDPOINT, RUN_ID_ENV, new_run_id
from transport.session import alive_services, open_session, query_json

if TYPE_CHECKING:
    from deploy.recorder import Recorder
    from deploy.results import RunResult
    from sim.scenario import Scenario

log = logging.getLogger("dynobs.launcher")


def score_table(result: RunResult) -> str:
    """The design §7 score of one recorded run, formatted as ``dynobs eval`` prints it."""
    from deploy.results import eval_json, format_table

    doc = eval_json([result], list(result.methods))
    return format_table(doc, [result])


@dataclass(frozen=True)
class RunOutcome:
    """What :func:`execute` returns: the exit status and, when recorded, the scored run."""

    code: int
    """0 ok, 1 a service failed, 2 bad command line or graph, 130 interrupted."""
    result: RunResult | None = None
    """The recorded run (None when not recorded, or stopped before it finished)."""
    missing: Mapping[str, Sequence[int]] = field(default_factory=dict)
    """Streams (``truth`` or a method) with the seqs the recorder never received."""
    statuses: Mapping[str, Any] = field(default_factory=dict)
    """The services' final admin status replies, by key."""


def run(opts: RunOptions) -> int:
    """The whole ``dynobs run``; see the module docstring for the order and exit status."""
    return execute(opts).code


def report_end(
    statuses: Mapping[str, Any] | None,
    recorded: RunResult | None,
    missing: Mapping[str, Sequence[int]] | None,
    supervisor: Supervisor,
) -> None:
    """Print the end-of-run tables; every child that exited badly is added to its failed."""
    from deploy.recorder import describe_missing

    if statuses:
        say(counts_table(statuses))
        say(overload_table(statuses))
    if recorded is not None:
        say(score_table(recorded))
        if missing:
            warn("warning: the recorder did not receive everything, so the score is not the "
                 "whole run's:\n" + describe_missing(missing))
    restarts = supervisor.restarts()
    if restarts:
        warn("restarted: " + ", ".join(f"{n} ×{k}" for n, k in sorted(restarts.items())))
    supervisor.report_exits()


def _prepare(opts: RunOptions) -> tuple[Scenario | None, list[str], Graph] | RunOutcome:
    """The scenario, the methods and the graph to run, or the exit-2 outcome saying why."""
    from sim.scenario import ScenarioError, load_scenario

    if opts.bag is not None:  # a recording as the sensor, no scenario (deploy/bag_run.py)
        from deploy.bag_run import prepare_bag

        bag = prepare_bag(opts)
        return RunOutcome(bag) if isinstance(bag, int) else bag
    if not opts.scenario.is_file():
        warn(f"error: scenario {opts.scenario} not found")
        return RunOutcome(2)
    try:
        scenario = load_scenario(opts.scenario)
        methods = loadable_methods(opts.methods)
        g, warnings = plan(load_graph(opts.graph), opts, methods, scenario)
    except (ScenarioError, ValueError) as exc:
        warn(f"error: {exc}")
        return RunOutcome(2)
    for w in warnings:
        warn(f"warning: {w}")
    return scenario, methods, g


def _scoring_recorder(opts: RunOptions, scenario: Scenario, g: Graph,
                      session: Any) -> Recorder:
    """The scoring recorder, declared on the router's own `session` (deploy/recorder.py)."""
    from deploy.recorder import Recorder, RunAccumulator

    accumulator = RunAccumulator(scenario.name, scenario.samples, tuple(scored_methods(g)),
                                 float(scenario.robot.radius), features=has_features(g))
    recorder = Recorder(accumulator, session, opts.robot)
    recorder.__enter__()
    return recorder


def _until_done(sup: Supervisor, session: Any, opts: RunOptions,
                recorder: Recorder | None) -> None:
    """Poll the supervisor and print a status line per interval until the simulator is done.

    Done is the simulator's ``alive/simulator/done`` token (:func:`protocol.keys.done`,
    watched with history, so one declared before the watch counts), or ``done`` in the
    simulator's reply to the status line's query: the simulator is not asked for its status
    just to learn that (decision: docs/decisions/perf-lockstep.md)."""
    admin_all = keys.admin("*", "status", opts.robot)
    sim_key = keys.admin(SIMULATOR, "status", opts.robot)
    done = threading.Event()
    watch = session.liveliness().declare_subscriber(
        keys.done(SIMULATOR, opts.robot),
        lambda s: done.set() if s.kind == zenoh.SampleKind.PUT else None, history=True)
    started = time.monotonic()
    next_line = started + opts.status_interval_s
    try:
        while True:
            sup.poll()
            if done.is_set():
                return
            if recorder is not None:
                recorder.drain()  # keeps the decoding spread over the run
            if time.monotonic() >= next_line:
                st = query_json(session, admin_all, 0.5)
                sim_status = st.get(sim_key)
                if isinstance(sim_status, dict) and sim_status.get("done"):
                    return
                say(status_line(st, time.monotonic() - started))
                next_line += opts.status_interval_s
            done.wait(0.2)
    finally:
        watch.undeclare()


def _linger(sup: Supervisor) -> None:
    """``--viz-linger``: the run is done; everything stays up (the viewer shows the last
    sample, status still answers) until Ctrl-C, which then ends the run normally."""
    say("run done; the viewer stays up until Ctrl-C (--viz-linger)")
    try:
        while True:
            sup.poll()
            time.sleep(0.5)
    except KeyboardInterrupt:
        say("stopping")


def execute(opts: RunOptions) -> RunOutcome:
    """:func:`run`, also returning the recording (for ``dynobs eval --pipeline``)."""
    from deploy.recorder import SERVICE as RECORDER

    prepared = _prepare(opts)
    if isinstance(prepared, RunOutcome):
        return prepared
    scenario, methods, g = prepared
    try:
        router = run_router(opts, g)  # plain, or secured by --secure DIR (docs/security.md)
    except ValueError as exc:  # transport.auth.SecretsError: a missing identity, a bad file
        warn(f"error: {exc}")
        return RunOutcome(2)
    source = opts.bag.path.name if opts.bag else opts.scenario.name
    say(f"dynobs run: {source}, methods {', '.join(methods) or 'none'}, "
        f"{'realtime' if opts.realtime else 'lockstep'}, "
        f"{'closed' if any(s.name == 'controller' for s in g.services) else 'open'} loop, "
        f"router {opts.listen}, "
        f"{secured_note(opts.secure) if opts.secure is not None else UNSECURED}")
    run_id = new_run_id()  # the router's Zenoh id: its services join it and no other
    session = open_session({**router, "id": run_id})
    sup = Supervisor(lambda: alive_services(session, opts.robot, timeout_s=0.5),
                     width=max(len(s.name) for s in g.services), env={RUN_ID_ENV: run_id})
    interrupted = finished = False
    final: dict[str, Any] = {}
    recorder: Recorder | None = None
    recorded: RunResult | None = None
    missing: dict[str, list[int]] = {}
    services = process_specs(g, opts)
    with sup:
        try:
            observers = observer_specs(opts)
            sup.start_all(observers)
            want = set(opts.wait_for) | {o.name for o in observers}
            if opts.score and scenario is not None:
                recorder = _scoring_recorder(opts, scenario, g, session)
                want.add(RECORDER)
            sup.start_all(services[:-1])
            want |= {s.name for s in services[:-1]}
            sup.wait_alive(want, opts.start_timeout_s)
            sup.start(services[-1])
            _until_done(sup, session, opts, recorder)
            finished = True
            if opts.viz and opts.viz_linger:
                _linger(sup)
            if opts.realtime:
                time.sleep(0.5)  # the last sample through the pipeline before the counts
            final = query_json(session, keys.admin("*", "status", opts.robot), 1.0)
            if recorder is not None:
                recorder.wait_complete(opts.record_timeout_s)
        except KeyboardInterrupt:
            interrupted = True
            warn("interrupted, stopping services")
        except ServiceFailed as exc:
            warn(f"error: {exc}")
        finally:
            if not final and not interrupted:
                with contextlib.suppress(Exception):
                    final = query_json(session, keys.admin("*", "status", opts.robot), 1.0)
            sup.stop_all()
            if recorder is not None:
                recorder.drain()
                if finished:
                    recorded = recorder.accumulator.result()
                    missing = recorder.accumulator.missing()
                recorder.close()
            session.close()
    report_end(final, recorded, missing, sup)
    if interrupted:
        return RunOutcome(130, recorded, missing, final)
    if sup.failed:
        warn(f"failed: {', '.join(sup.failed)}")
    return RunOutcome(1 if sup.failed else 0, recorded, missing, final)


def add_parser(subparsers: Any) -> None:
    p = subparsers.add_parser("run", help="run the whole pipeline on this host",
                              description=__doc__,
                              formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("scenario", nargs="*", type=Path, default=[DEFAULT_SCENARIO],
                   help="one or more scenario files, run one after another (default fig18)")
    p.add_argument("--methods", default=None,
                   help="comma-separated classifiers (default: every registered one that "
                        "loads; 'none' for the spine only)")
    pace = p.add_mutually_exclusive_group()
    pace.add_argument("--realtime", action="store_true")
    pace.add_argument("--lockstep", action="store_true", help="(default)")
    p.add_argument("--listen", default=DEFAULT_ROUTER_ENDPOINT, metavar="ENDPOINT")
    p.add_argument("--robot", default=keys.DEFAULT_ROBOT)
    p.add_argument("--graph", type=Path, default=DEFAULT_GRAPH)
    p.add_argument("--start-timeout-s", type=float, default=60.0)
    p.add_argument("--await-timeout-s", type=float, default=10.0)
    p.add_argument("--wait-for", action="append", default=[], metavar="SERVICE",
                   help="also wait for this external service's alive token (repeatable)")
    p.add_argument("--without", action="append", default=[], metavar="SERVICE",
                   help="do not start this service of the graph, e.g. controller (repeatable)")
    p.add_argument("--fusion-deadline-s", type=float, default=None,
                   help="fusion's per-seq deadline (default: half the await timeout in "
                        "lockstep, the fusion node's own in real time)")
    p.add_argument("--fusion-rule", default=None,
                   choices=("track", "majority", "evidence", "weighted", "any", "unanimous"),
                   help="fusion's vote rule (default: the fusion node's, majority)")
    p.add_argument("--treat-all-static", action="store_true",
                   help="the controller ignores the tracks' velocities (what classification buys)")
    p.add_argument("--record", type=Path, default=None, metavar="FILE.mcap",
                   help="also record every message of the run into FILE.mcap (dynobs record)")
    p.add_argument("--viz", action="store_true",
                   help="also run the live viewer: a Foxglove WebSocket server on 127.0.0.1 "
                        "(python -m deploy.viz)")
    p.add_argument("--viz-port", type=int, default=8765, metavar="PORT",
                   help="the viewer's WebSocket port (default 8765; 0 = any free port)")
    p.add_argument("--viz-linger", action="store_true",
                   help="with --viz: after the run keep the viewer up until Ctrl-C")
    p.add_argument("--with", dest="with_services", action="append", default=[],
                   metavar="SERVICE",
                   help="also start this opt-in service of the graph, e.g. ros2: the ROS 2 "
                        "bridge (docs/ros2.md) (repeatable)")
    p.add_argument("--no-score", dest="score", action="store_false",
                   help="no recorder, no score table at the end")
    from services.bag.node import add_bag_arguments

    add_bag_arguments(p)  # --bag PATH and what to play of it (issue #11)
    p.add_argument("--set", dest="set", action="append", default=[],
                   metavar="SERVICE.FIELD=VALUE",
                   help="a config field of one service, e.g. features.min_beams=3, "
                        "mba.pemd.crossing_px=12, fusion.node.deadline_s=0.2 (repeatable; "
                        "after the graph's [params])")
    p.add_argument("--secure", type=Path, default=None, metavar="DIR",
                   help="identities and default-deny access control from this secrets "
                        "directory (dynobs secrets init DIR; docs/security.md)")
    p.set_defaults(func=run_from_args)


def run_from_args(args: argparse.Namespace) -> int:
    methods: list[str] | None = None
    if args.methods is not None:
        methods = [] if args.methods.strip() in ("", "none") else [
            m.strip() for m in args.methods.split(",") if m.strip()
        ]
    scenarios: list[Path] = list(args.scenario)
    listen_warning = open_listen_warning(args.listen, args.secure)
    if listen_warning is not None:
        say(listen_warning, sys.stderr)
    if args.record is not None and not args.record.parent.is_dir():  # before anything starts
        say(f"error: --record {args.record}: no folder {args.record.parent}", sys.stderr)
        return 2
    try:
        opts = RunOptions(
            scenario=scenarios[0],
            methods=methods,
            realtime=args.realtime,
            listen=args.listen,
            robot=args.robot,
            graph=args.graph,
            start_timeout_s=args.start_timeout_s,
            await_timeout_s=args.await_timeout_s,
            wait_for=tuple(args.wait_for),
            score=args.score,
            exclude=tuple(args.without),
            fusion_deadline_s=args.fusion_deadline_s,
            treat_all_static=args.treat_all_static,
            fusion_rule=args.fusion_rule,
            record=args.record,
            viz=args.viz,
            viz_port=args.viz_port,
            viz_linger=args.viz_linger,
            with_services=tuple(args.with_services),
            params=parse_service_sets(args.set),
            bag=_bag_config(args),
            secure=args.secure,
        )
    except ValueError as exc:
        say(f"error: {exc}", sys.stderr)
        return 2
    if len(scenarios) == 1:
        return run(opts)
    return run_many(opts, scenarios)


def _bag_config(args: argparse.Namespace) -> Any:
    """``--bag`` and its options as a BagConfig, or None without ``--bag``."""
    if args.bag is None:
        return None
    from services.bag.node import bag_config_from_args

    return bag_config_from_args(args)


def record_path_for(record: Path, scenario: Path) -> Path:
    """With several scenarios, ``--record run.mcap`` writes ``run-<scenario>.mcap`` for each."""
    return record.with_name(f"{record.stem}-{scenario.stem}{record.suffix or '.mcap'}")


def run_many(opts: RunOptions, scenarios: Sequence[Path]) -> int:
    """``dynobs run A B ...``: each scenario as its own run (a fresh router and fresh
    services, so no state carries over), one after another, then the score pooled over all
    of them. Stops at Ctrl-C; the exit status is the first non-zero one, else 0."""
    from deploy.results import common_methods, eval_json, format_table

    code = 0
    results: list[RunResult] = []
    for k, scenario in enumerate(scenarios, 1):
        say(f"=== {k}/{len(scenarios)}: {scenario}")
        one = dataclasses.replace(
            opts, scenario=scenario,
            record=None if opts.record is None else record_path_for(opts.record, scenario),
        )
        outcome = execute(one)
        if outcome.result is not None:
            results.append(outcome.result)
        if outcome.code != 0 and code == 0:
            code = outcome.code
        if outcome.code == 130:
            break
    if len(results) > 1:
        say(f"=== pooled over {len(results)} scenarios")
        say(format_table(eval_json(results, common_methods(results)), results))
    return code
