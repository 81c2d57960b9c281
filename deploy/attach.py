"""``dynobs launch --add``: attach one more service to a running pipeline.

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
it cleanly, as does ``dynobs stop ROBOT NAME``, and it dies with this command even when this
command is SIGKILLed (``PR_SET_PDEATHSIG``, set by the child itself at startup:
:mod:`services.parent_death`, as the supervisor's children). ``--detach``:
returns once the token is up and leaves the service running in its own session (``--log
FILE`` keeps its output).

Either way the service belongs to the run it was added to: its run id is the Zenoh id of the
router at ``--connect`` (:data:`transport.config.RUN_ID_ENV`), so it exits when that router
is gone for longer than :data:`transport.config.ROUTER_GRACE_S`, and at once when the port
answers with another run's router (:mod:`services.run_guard`): it never joins a later run.

Exit status: the service's own (0 after a clean stop), 130 after Ctrl-C, 1 when it failed to
start or to stop cleanly, 2 for a bad request.
"""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from types import FrameType
from typing import IO, Any

from deploy.graph import DEFAULT_GRAPH, ServiceSpec, load_graph
from deploy.launch_file import CLASSIFIER_PREFIX
from deploy.run_plan import check_classifier
from protocol import keys
from services.parent_death import child_env
from transport.auth import Identity
from transport.config import RUN_ID_ENV
from transport.session import client_session


@dataclass(frozen=True)
class AddRequest:
    """One ``--add`` resolved against the graph."""

    spec: ServiceSpec
    """The graph's service (a per-method template already instantiated)."""
    argv: tuple[str, ...]
    """The command that starts it."""


def resolve(what: str, connect: str, robot: str, graph_path: Path = DEFAULT_GRAPH,
            scenario: Path | None = None, secure: Path | None = None) -> AddRequest:
    """The command for ``--add WHAT``; ValueError naming what is wrong. `secure`: the
    service authenticates as itself from that secrets directory (docs/security.md)."""
    keys.robot_prefix(robot)
    graph = load_graph(graph_path)
    if what.startswith(CLASSIFIER_PREFIX):
        method = what.removeprefix(CLASSIFIER_PREFIX)
        if not method:
            raise ValueError("--add: classifier:METHOD needs a method name")
        check_classifier(method)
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
    argv = (sys.executable, "-m", spec.module, "--connect", connect, "--robot", robot,
            *(("--secure", str(secure)) if secure is not None else ()), *extra)
    return AddRequest(spec, argv)


def router_id(session: Any) -> str:
    """The run id of the pipeline `session` is attached to: its router's Zenoh id."""
    routers = sorted(str(z) for z in session.info.routers_zid())
    if len(routers) != 1:
        raise ValueError(f"expected one router, connected to {len(routers)}")
    return routers[0]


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
               grace_s: float = 5.0, identity: Identity | None = None) -> int:
    """Start `request`'s service; see the module doc for the exit status. `identity`: who
    this command is on a secured router (an operator, to see the tokens)."""
    name = request.spec.name
    session = client_session(connect, identity=identity)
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
        try:
            run_id = router_id(session)
        except ValueError as exc:  # the router went away since the session opened
            _say(f"dynobs launch: no run at {connect}: {exc}")
            return 1
        if detach:
            log = open(log_file, "a") if log_file is not None else None  # noqa: SIM115
            out: Any = log if log is not None else subprocess.DEVNULL
        else:
            out = None  # the terminal
        proc = subprocess.Popen(
            list(request.argv), stdin=subprocess.DEVNULL, stdout=out,
            stderr=subprocess.STDOUT if log is not None else out,
            # Foreground: the child sets PR_SET_PDEATHSIG itself at startup
            # (services/parent_death.py; no preexec_fn while our Zenoh threads run).
            env=dict(os.environ, PYTHONUNBUFFERED="1", **{RUN_ID_ENV: run_id},
                     **({} if detach else child_env())),
            # Own session: a terminal Ctrl-C reaches only us, and we stop it cleanly; with
            # --detach it outlives us (but not its run's router), else it dies with us.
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
        _say(f"launched {name} (pid {proc.pid}) for robot {robot} at {connect}, run {run_id}"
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
