"""The ``dynobs`` console script: a thin, lazy dispatcher over subcommand modules.

Each command lives in its own module (:data:`COMMANDS`); the parser imports only the module
of the command being run, so ``dynobs --help`` and ``dynobs status`` pay for no numpy, torch
or Zenoh they do not use. Built in: ``run`` (:mod:`deploy.launcher`), ``echo`` and
``status`` (here), and the ``train`` group whose models come from the modules in
:data:`TRAINERS` (``add_train_parser``). Every other module contributes its commands through
``add_parser(subparsers)``; each parser sets ``func`` (or the module exposes ``run(args)``),
which returns the exit status. A module that fails to import is reported as a warning and
never breaks the other commands.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import importlib.util
import json
import math
import sys
from collections.abc import Sequence
from typing import Any

COMMANDS: dict[str, tuple[str, str]] = {
    "run": ("deploy.launcher", "run the whole pipeline on this host"),
    "echo": ("deploy.cli", "print the messages on a key expression"),
    "status": ("deploy.cli", "status of every live service of a robot"),
    "train": ("deploy.cli", "regenerate a learned model from simulated experience"),
    "eval": ("deploy.evaluate", "score the methods against ground truth (design §7)"),
    "fit": ("deploy.fit", "fit a number the code loads, on dev scenes only"),
    "bench": ("bench.cli", "measure compute cost, scaling and Zenoh latency"),
    "sta": ("services.classifiers.sta.train", "ask the STA network about one experience"),
    "swap": ("deploy.swap", "swap a running classifier for another, or reload its weights"),
    "stop": ("deploy.swap", "ask a running service to exit cleanly"),
    "record": ("deploy.record", "record a robot's messages into an MCAP file"),
    "replay": ("deploy.replay", "publish an MCAP recording back onto Zenoh"),
    "render": ("deploy.render", "draw a recorded run (MCAP) as PNGs"),
    "export": ("deploy.ros2_export", "convert a recording (MCAP) into a ROS 2 bag"),
    "ros2": ("deploy.ros2_cli", "ROS 2: the bridge over rmw_zenoh (dynobs ros2 bridge)"),
    "launch": ("deploy.launch", "start this host's share of a launch file, or attach a service "
               "to a running pipeline"),
    "secrets": ("deploy.secrets", "make the identities of a secured deployment"),
}
"""Command -> (the module that defines it, its one-line help for ``dynobs --help``).
``tests/deploy/test_cli.py`` checks each line against the module's own parser."""

TRAINERS = ("services.classifiers.sta.train",)
"""Modules with ``add_train_parser``: the models under ``dynobs train``."""


def _jsonish(value: Any) -> Any:
    if isinstance(value, float) and not math.isfinite(value):
        return str(value)
    if isinstance(value, dict):
        return {k: _jsonish(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_jsonish(v) for v in value]
    if isinstance(value, bytes):
        return f"<{len(value)} bytes>"
    return value


def format_message(key: str, payload: bytes) -> str:
    """One line: the key and the message as JSON, or why the codec rejects it."""
    from protocol import ProtocolError, decode, unpack

    try:
        decode(payload)
        body = json.dumps(_jsonish(unpack(payload)), separators=(",", ":"))
    except ProtocolError as exc:
        body = f"<rejected: {exc}>"
    return f"{key}: {body}"


def echo(args: argparse.Namespace) -> int:
    import queue

    from deploy.secure import operator_session
    from protocol import keys

    expr = keys.full_key(args.keyexpr, args.robot)
    inbox: queue.Queue[tuple[str, bytes]] = queue.Queue(maxsize=10_000)

    def on_sample(sample: Any) -> None:
        # A console that cannot keep up loses lines, not the process.
        with contextlib.suppress(queue.Full):
            inbox.put_nowait((str(sample.key_expr), sample.payload.to_bytes()))

    session = operator_session(args, args.robot, "echo")
    try:
        session.declare_subscriber(expr, on_sample)
        shown = 0
        while args.count is None or shown < args.count:
            try:
                key, payload = inbox.get(timeout=0.2)
            except queue.Empty:
                continue
            print(format_message(key, payload), flush=True)
            shown += 1
    except KeyboardInterrupt:
        pass
    finally:
        session.close()
    return 0


def config_lines(reply: Any) -> list[str]:
    """A service's ``admin/{service}/config`` reply as ``dynobs status --config`` prints it:
    what it runs (scenario, method ...) on one line, then its effective config one field a
    line, by the name ``--set`` gives it (``node.FIELD`` for the node's own settings)."""
    from services.params import NODE, effective_assignments

    if not isinstance(reply, dict):
        return [f"config: {reply!r}"]
    if "config" not in reply and NODE not in reply:  # not services.params.published()
        reply = {"config": reply}
    info = {k: v for k, v in reply.items() if k not in ("config", NODE)}
    lines = ["config: " + " ".join(f"{k}={json.dumps(v)}" for k, v in info.items())
             if info else "config:"]
    for name, value in effective_assignments(reply).items():
        lines.append(f"  {name} = {value if isinstance(value, str) else json.dumps(value)}")
    return lines


def _service_of_admin_key(key: str) -> str:
    """``dynobs/r1/admin/{service}/config`` -> the service."""
    parts = key.split("/")
    return parts[-2] if len(parts) >= 2 else key


OWN_LINES = frozenset({"service", "robot", "keys", "pid", "uptime_s", "last_error", "inbox",
                       "inbox_depth", "inbox_peak", "dropped", "latency_ms"})
"""Status fields ``dynobs status`` shows on lines of their own, not as ``k=v``."""


def status(args: argparse.Namespace) -> int:
    from deploy.secure import operator_session
    from deploy.status import overload_text
    from protocol import keys
    from transport.session import alive_services, query_json

    session = operator_session(args, args.robot, "status")
    try:
        names = alive_services(session, args.robot, timeout_s=args.timeout_s)
        replies = query_json(session, keys.admin("*", "status", args.robot), args.timeout_s)
        configs = ({_service_of_admin_key(k): v for k, v in query_json(
            session, keys.admin("*", "config", args.robot), args.timeout_s).items()}
            if args.config else {})
    finally:
        session.close()
    by_service = {str(v.get("service", k)): v for k, v in replies.items()}
    if args.json:
        doc: dict[str, Any] = {"alive": sorted(names), "status": by_service}
        if args.config:
            doc["config"] = configs
        print(json.dumps(doc, indent=2))
        return 0 if names else 1
    if not names and not by_service:
        print(f"no live services for robot {args.robot} at {args.connect}")
        return 1
    for name in sorted(names | set(by_service)):
        st = by_service.get(name)
        if st is None:
            print(f"{name}: alive, no status reply")
            continue
        flag = "" if name in names else " (no liveliness token)"
        extra = {k: v for k, v in st.items() if k not in OWN_LINES}
        print(f"{name}{flag}: pid {st.get('pid')} up {st.get('uptime_s')} s "
              + " ".join(f"{k}={v}" for k, v in extra.items()))
        print(f"  {overload_text(st)}")
        prefix = keys.robot_prefix(args.robot) + "/"
        for key, c in sorted(st.get("keys", {}).items()):
            print(f"  {key.removeprefix(prefix):<28} received {c['received']:>6}  "
                  f"published {c['published']:>6}  rejected {c['rejected']:>4}  "
                  f"dropped {c['dropped']:>4}"
                  + "".join(f"  {r} {n}" for r, n in sorted(c.get("rejected_by", {}).items())))
        if st.get("last_error"):
            print(f"  last error: {st['last_error']}")
        if args.config:
            for line in (config_lines(configs[name]) if name in configs
                         else ["config: no reply"]):
                print(f"  {line}")
    return 0


def _add_echo(sub: Any) -> None:
    from deploy.secure import add_secure_arguments
    from protocol import keys
    from transport.config import DEFAULT_ROUTER_ENDPOINT

    p = sub.add_parser("echo", help=COMMANDS["echo"][1])
    p.add_argument("keyexpr", help="key expression, absolute or relative to dynobs/{robot}/")
    p.add_argument("--connect", default=DEFAULT_ROUTER_ENDPOINT, metavar="ENDPOINT")
    p.add_argument("--robot", default=keys.DEFAULT_ROBOT)
    p.add_argument("--count", type=int, default=None, help="stop after N messages")
    add_secure_arguments(p)
    p.set_defaults(func=echo)


def positive_seconds(text: str) -> float:
    """An argparse type: a finite number of seconds > 0 (a bad one exits 2 with a message)."""
    import math

    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"must be a positive number of seconds, got {text}")
    return value


def bad_robot(args: argparse.Namespace) -> str | None:
    """The error for a bad ``--robot`` / ROBOT of any command, None if it is fine or absent."""
    from protocol import keys

    robot = getattr(args, "robot", None)
    if not isinstance(robot, str):
        return None
    try:
        keys.robot_prefix(robot)
    except ValueError as exc:
        return str(exc)
    return None


def _add_status(sub: Any) -> None:
    from deploy.secure import add_secure_arguments
    from protocol import keys
    from transport.config import DEFAULT_ROUTER_ENDPOINT

    p = sub.add_parser("status", help=COMMANDS["status"][1])
    p.add_argument("robot", nargs="?", default=keys.DEFAULT_ROBOT)
    p.add_argument("--connect", default=DEFAULT_ROUTER_ENDPOINT, metavar="ENDPOINT")
    p.add_argument("--timeout-s", type=positive_seconds, default=1.0)
    p.add_argument("--json", action="store_true")
    p.add_argument("--config", action="store_true",
                   help="also each service's effective config, by its --set names")
    add_secure_arguments(p)
    p.set_defaults(func=status)


def _add_train(sub: Any, problems: list[str]) -> None:
    train = sub.add_parser("train", help=COMMANDS["train"][1])
    train_sub = train.add_subparsers(dest="what", metavar="MODEL", required=True)
    for name in TRAINERS:
        module = _import(name, problems)
        add_train = getattr(module, "add_train_parser", None)
        if add_train is not None:
            add_train(train_sub)


def _import(name: str, problems: list[str]) -> Any:
    """The module `name`, or None (missing: silently; failing: a warning in `problems`)."""
    try:
        if importlib.util.find_spec(name.partition(".")[0]) is None:
            return None
        return importlib.import_module(name)
    except Exception as exc:
        problems.append(f"{name}: {type(exc).__name__}: {exc}")
        return None


def _add_from_module(sub: Any, name: str, problems: list[str]) -> None:
    """Every command module `name` defines, with ``func`` defaulting to its ``run``."""
    module = _import(name, problems)
    add = getattr(module, "add_parser", None)
    if add is None:
        return
    before = set(sub.choices)
    add(sub)
    run_fn = getattr(module, "run", None)
    for cmd in set(sub.choices) - before:
        if sub.choices[cmd].get_default("func") is None and run_fn is not None:
            sub.choices[cmd].set_defaults(func=run_fn)


def build_parser(command: str | None = None) -> tuple[argparse.ArgumentParser, list[str]]:
    """The parser with `command` complete (its module imported) and every other command a
    placeholder that only lists it; the warnings of a module that failed to import."""
    parser = argparse.ArgumentParser(prog="dynobs", description="dynobs: which things move?")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    problems: list[str] = []
    module = COMMANDS[command][0] if command in COMMANDS else None
    for name, (owner, help_text) in COMMANDS.items():
        if name in sub.choices:
            continue
        if name != command and owner == module:
            continue  # added below, with `command`, by its own module
        if name != command:
            if owner == "deploy.cli" or importlib.util.find_spec(owner.partition(".")[0]):
                sub.add_parser(name, help=help_text, add_help=False)
        elif name == "run":
            from deploy import launcher

            launcher.add_parser(sub)
        elif name == "echo":
            _add_echo(sub)
        elif name == "status":
            _add_status(sub)
        elif name == "train":
            _add_train(sub, problems)
        else:
            _add_from_module(sub, owner, problems)
    return parser, problems


def main(argv: Sequence[str] | None = None) -> int:
    args_list = list(sys.argv[1:] if argv is None else argv)
    # Only the command being run is imported: `dynobs --help` and the control commands stay fast.
    first = next((a for a in args_list if not a.startswith("-")), None)
    parser, problems = build_parser(first if first in COMMANDS else None)
    for p in problems:  # a subcommand whose module fails to import must not vanish silently
        print(f"warning: {p}", file=sys.stderr)
    args = parser.parse_args(args_list)
    func = getattr(args, "func", None)
    if func is None:
        parser.print_help()
        return 2
    problem = bad_robot(args)
    if problem is not None:  # every command taking --robot or ROBOT (issue #16)
        print(f"dynobs {args.command}: {problem}", file=sys.stderr)
        return 2
    try:
        return int(func(args) or 0)
    except Exception as exc:
        from transport.session import CredentialsRefused, PortInUse, is_transport_error

        if not is_transport_error(exc):
            raise
        print(f"dynobs {args.command}: {exc}", file=sys.stderr)
        # --secure's bad credentials and a port in use are bad input: exit 2
        return 2 if isinstance(exc, CredentialsRefused | PortInUse) else 1
