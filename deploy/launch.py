"""``dynobs launch``: the service graph spread over hosts (design §8), and attaching one service.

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
tokens; the host that runs the simulator also waits for every other service of the run (on
whichever host) and, unless scoring is off, its recorder, then starts the simulator. The
other hosts wait for the simulator's status ``done``. Each launcher declares
``alive/launch-{host}`` and serves ``admin/launch-{host}/status``; when the simulator is
done the other hosts stop their services and leave, and the simulator's host, once they are
gone (or after a timeout), reads the final counts, prints them and the score table, and
stops its own. A host whose launcher token vanishes before the run is done (it crashed, was
stopped, or lost the network) fails the run on every other host once it has been gone for
:data:`deploy.host_run.HOST_AWAY_GRACE_S`; one back sooner (a dropout: the routers link
again by themselves) is waited for (:mod:`deploy.host_run`). Each host's router has a fresh
Zenoh id, the run id its services join and no other router (:mod:`services.run_guard`).

``dynobs launch --add classifier:METHOD`` attaches one more service to a running pipeline
(:mod:`deploy.attach`); ``--make-certs`` is :mod:`deploy.certs`. The launch file's schema is
:mod:`deploy.launch_file`, one host's share of it :mod:`deploy.host_plan`, and this host's
processes are owned by :class:`deploy.supervisor.Supervisor`, as in ``dynobs run``.

Exit status: the service's own (0 after a clean stop) for ``--add``, and 0 for a host share
whose run finished with every one of its services exiting 0; 130 after Ctrl-C, 1 when a
service failed to start or to stop cleanly (or another host went away), 2 for a bad request
or launch file.
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

from deploy.attach import launch_add, resolve
from deploy.certs import run_make_certs
from deploy.graph import DEFAULT_GRAPH
from deploy.host_plan import HostPlan, plan_host
from deploy.host_run import HostRun, Timeouts, recorder_for
from deploy.launch_file import LaunchFile, load_launch
from deploy.launcher import report_end
from deploy.secure import (
    UNSECURED,
    add_secure_arguments,
    identity_from,
    open_listen_warning,
    secured_note,
)
from deploy.supervisor import ServiceFailed, say, warn
from protocol import keys
from transport.config import DEFAULT_ROUTER_ENDPOINT, new_run_id
from transport.session import open_session

if TYPE_CHECKING:
    from deploy.recorder import Recorder


def _banner(plan_: HostPlan) -> str:
    launch = plan_.launch
    peers = ", ".join(plan_.router["connect/endpoints"]) or "nobody"
    return (f"dynobs launch: {launch.name}, host {plan_.host.name} "
            f"({', '.join(s.name for s in plan_.local)}), "
            f"{'realtime' if launch.realtime else 'lockstep'}, router listening on "
            f"{', '.join(plan_.router['listen/endpoints'])}, connecting to {peers}"
            + (" (mutual TLS)" if launch.tls is not None else "")
            + ", " + (secured_note(plan_.opts.secure) if plan_.opts.secure is not None
                      else UNSECURED))


def launch_host(plan_: HostPlan, start_timeout_s: float = 60.0, peer_timeout_s: float = 600.0,
                grace_s: float = 5.0, quit_timeout_s: float = 20.0,
                status_interval_s: float = 1.0) -> int:
    """Run `plan_`'s share of the launch until the simulator is done; see the module doc.

    `start_timeout_s`: this host's services must be up within it. `peer_timeout_s`: the
    simulator's host waits this long for the other hosts' services, the others this long for
    the simulator to start (hosts are started by hand, in any order). `quit_timeout_s`: after
    the run, how long the simulator's host waits for the others to stop theirs first.
    `grace_s` is not used any more: the supervisor's stop grace applies.
    """
    del grace_s
    say(_banner(plan_))
    run_id = new_run_id()  # this host's router's Zenoh id: its services join it and no other
    session = open_session({**plan_.router, "id": run_id})
    run = HostRun(plan_, session, Timeouts(start_timeout_s, peer_timeout_s, quit_timeout_s,
                                             status_interval_s), run_id)
    admin_key = keys.admin(plan_.host.launcher, "status", run.robot)
    declared = [session.liveliness().declare_token(keys.alive(plan_.host.launcher, run.robot)),
                session.declare_queryable(
                    admin_key, lambda q: q.reply(admin_key, json.dumps(run.state.reply())))]
    interrupted = False
    problems: list[str] = []
    recorder: Recorder | None = None
    final: dict[str, Any] = {}
    recorded = missing = None
    with run.sup:
        try:
            recorder = recorder_for(plan_, session)
            run.start(recorder)
            run.until_done(recorder)
            run.finished = True
            run.state.state = "done"
            if plan_.launch.realtime:
                time.sleep(0.5)  # the last sample through the pipeline before the counts
            final = run.final_statuses(recorder)
        except KeyboardInterrupt:
            interrupted = True
            warn("interrupted, stopping services")
        except ServiceFailed as exc:
            warn(f"error: {exc}")
            problems.append(str(exc))
        finally:
            run.state.state = "stopping"
            run.sup.stop_all()
            if recorder is not None:
                recorder.drain()
                if run.finished:
                    recorded = recorder.accumulator.result()
                    missing = recorder.accumulator.missing()
                recorder.close()
            for handle in reversed(declared):
                handle.undeclare()
            session.close()
    report_end(final, recorded, missing, run.sup)
    if interrupted:
        return 130
    problems += [n for n in run.sup.failed if not any(n in p for p in problems)]
    if problems:
        warn(f"host {plan_.host.name} failed: {'; '.join(problems)}")
        return 1
    return 0


def _warn_open_listen(launch: LaunchFile, host: str | None, secure: Path | None) -> None:
    """``dynobs run --listen``'s warning for each of this host's listen endpoints that other
    hosts can reach, unless ``--secure``."""
    spec = launch.host(host)
    for endpoint in spec.listen:
        warning = open_listen_warning(endpoint, secure, f"{launch.source}: host.{spec.name}"
                                      ".listen")
        if warning is not None:
            warn(warning)


def run(args: argparse.Namespace) -> int:
    if args.make_certs is not None:
        given = [flag for flag, value in (("--add", args.add), ("--host", args.host),
                                          ("--robot", args.robot), ("--detach", args.detach),
                                          ("--connect", args.connect)) if value]
        if given:
            warn(f"dynobs launch --make-certs: {', '.join(given)} do not go with it")
            return 2
        return run_make_certs(args.make_certs, args.hosts, args.launch_file, args.graph)
    if args.hosts is not None:
        warn("dynobs launch: --hosts only goes with --make-certs")
        return 2
    if args.launch_file is not None:
        if args.add is not None:
            warn("dynobs launch: give a launch file or --add, not both")
            return 2
        given = [flag for flag, value in (("--robot", args.robot), ("--detach", args.detach),
                                          ("--log", args.log)) if value]
        if given:
            warn(f"dynobs launch: {', '.join(given)} only go with --add (a launch file names "
                 "its robot; its host runs in the foreground)")
            return 2
        try:
            launch = load_launch(args.launch_file, args.graph)
            _warn_open_listen(launch, args.host, args.secure)
            host_plan = plan_host(launch, args.host, args.scenario, args.connect or (),
                                  args.graph, secure=args.secure,
                                  with_services=tuple(args.with_services))
        except Exception as exc:
            warn(f"dynobs launch: {exc}")
            return 2
        for w in host_plan.warnings:
            warn(f"warning: {w}")
        return launch_host(host_plan, start_timeout_s=args.start_timeout_s,
                           peer_timeout_s=args.peer_timeout_s)
    if args.add is None:
        warn("dynobs launch: give a launch file (LAUNCH.toml [--host NAME]) or "
             "--add classifier:METHOD")
        return 2
    if args.host is not None:
        warn("dynobs launch: --host needs a launch file")
        return 2
    connects = args.connect or [DEFAULT_ROUTER_ENDPOINT]
    if len(connects) != 1:
        warn("dynobs launch --add: give one --connect (the pipeline's router)")
        return 2
    connect = connects[0]
    robot = args.robot or keys.DEFAULT_ROBOT
    if args.secure is not None and not args.secure.is_dir():
        warn(f"dynobs launch --add: --secure {args.secure}: give the secrets directory (the "
             "service authenticates as itself from it)")
        return 2
    identity = identity_from(args, robot, "launch")  # the operator: sees the tokens
    try:
        request = resolve(args.add, connect, robot, args.graph, args.scenario, args.secure)
    except Exception as exc:
        warn(f"dynobs launch: {type(exc).__name__}: {exc}")
        return 2
    return launch_add(request, connect, robot, detach=args.detach, log_file=args.log,
                      start_timeout_s=args.start_timeout_s, identity=identity)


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
                        "[tls] table (with the cryptography package), then exit; hosts "
                        "from LAUNCH.toml or --hosts")
    p.add_argument("--hosts", default=None, metavar="NAME[=ADDRESS],...",
                   help="with --make-certs: the hosts and the addresses the others reach "
                        "them at (subjectAltName); a bare NAME takes LAUNCH.toml's address")
    p.add_argument("--graph", type=Path, default=DEFAULT_GRAPH)
    p.add_argument("--with", dest="with_services", action="append", default=[],
                   metavar="SERVICE",
                   help="also run this opt-in service of the graph on this host, e.g. ros2: "
                        "the ROS 2 bridge (docs/ros2.md) (repeatable)")
    add_secure_arguments(p)  # a launch file: the secrets DIR; --add: also its operator
    p.add_argument("--start-timeout-s", type=float, default=60.0,
                   help="how long this host's services may take to come up")
    p.add_argument("--peer-timeout-s", type=float, default=600.0,
                   help="with a launch file: how long to wait for the other hosts")
    p.set_defaults(func=run)
